# Progress of the trajectory the controller follows; published on every change of state.
uint8 IDLE=0
uint8 EXECUTING=1
uint8 SUCCEEDED=2
uint8 ABORTED=3
uint8 REJECTED=4
uint8 CANCELED=5
std_msgs/Header header
# header.stamp of the JointTrajectory this status is about
builtin_interfaces/Time trajectory_stamp
uint8 state
# largest |desired - actual| position error over the revolute joints when the state was set, rad
float64 max_position_error
string message
# the FollowJointTrajectory goal this trajectory came with (its UUID in hex)
string goal_id
# control_msgs/action/FollowJointTrajectory_Result's error code (0 SUCCESSFUL, -1 INVALID_GOAL,
# -2 INVALID_JOINTS, -4 PATH_TOLERANCE_VIOLATED, -5 GOAL_TOLERANCE_VIOLATED)
int32 error_code
