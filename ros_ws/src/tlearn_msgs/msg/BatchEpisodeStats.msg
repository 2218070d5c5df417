# Copies whose episode ended (terminal or truncated), from a learner node with batch:=K.
# Published at most every 50 ms, listing the episodes that ended since the last one.

std_msgs/Header header     # stamp: time of the round; frame_id unused
string agent               # node name of the agent
uint32[] copy              # index k of each copy listed (0-based)
uint32[] episode           # its episode that ended
uint64[] total_steps       # its actions applied since node start
float64[] episode_return   # undiscounted sum of rewards of that episode
int32[] final_state        # state the episode ended in
string[] policy_converged  # per copy: "true", "false" or "unknown" (see EpisodeStats)
bool[] truncated           # per copy: the episode was cut by the env's step limit
bool[] prefers_shift       # it prefers 1 -> 3 to 1 -> 2 (the report's behaviour shift)
