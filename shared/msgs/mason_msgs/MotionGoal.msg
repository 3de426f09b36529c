# A Move goal the planner accepted, for the record: its id and what it asked for.
std_msgs/Header header
# the action goal's UUID, as 32 hex digits
string goal_id
# time | minjerk | energy
string profile
string[] joint_names
# positions only; empty when named_sequence is used
trajectory_msgs/JointTrajectoryPoint[] waypoints
string named_sequence
