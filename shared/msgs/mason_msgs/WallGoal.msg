# A BuildWall goal the planner accepted, for the record: its id and the specification (TOML text).
std_msgs/Header header
# the action goal's UUID, as 32 hex digits
string goal_id
# time | minjerk | energy: the profile of every free-space segment
string profile
string spec_toml
