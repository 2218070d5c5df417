# Copies whose episode ended, from a learner node with batch:=K.
# Published at most every 50 ms, listing the episodes that ended since the last one.

std_msgs/Header header     # stamp: time of the round; frame_id unused
string agent               # node name of the agent
uint32[] copy              # index k of each copy listed (0-based)
uint32[] episode           # its episode that ended
uint64[] total_steps       # its actions applied since node start
float64[] episode_return   # undiscounted sum of rewards of that episode
int32[] final_state        # state the episode ended in
bool[] policy_converged    # its greedy policy is optimal where it matters (project's definition)
bool[] prefers_shift       # it prefers 1 -> 3 to 1 -> 2 (the report's behaviour shift)
