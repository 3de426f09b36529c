# Feedback and result of a wall goal: ACTIVE with the brick and phase under way, then SUCCEEDED,
# ABORTED or CANCELED with every brick's outcome. The BuildWall action's feedback and result, and on
# planner/wall_status for the record, with REJECTED and the reason for a refused goal.
uint8 ACCEPTED=0
uint8 ACTIVE=1
uint8 SUCCEEDED=2
uint8 ABORTED=3
uint8 REJECTED=4
uint8 CANCELED=5
std_msgs/Header header
string goal_id
uint8 state
# 0-based index of the brick being laid, and how many the wall has
uint32 brick
uint32 brick_count
# approach | descend | grasp | lift | transfer | place | release | retreat | return (empty when idle)
string phase
string message
BrickOutcome[] bricks
