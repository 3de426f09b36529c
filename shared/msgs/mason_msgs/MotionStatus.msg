# A Move goal's progress: the action's feedback and result, and on planner/status for the record,
# where a refused goal's reason appears too (REJECTED: the action protocol carries no reason).
uint8 ACCEPTED=0
uint8 ACTIVE=1
uint8 SUCCEEDED=2
uint8 ABORTED=3
uint8 REJECTED=4
uint8 CANCELED=5
std_msgs/Header header
string goal_id
uint8 state
uint32 segment
uint32 segment_count
string message
