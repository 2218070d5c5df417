# Summary an agent publishes at the end of each episode.
#
# The fault counters are counted since node start, not per episode. What the env ignored
# is in its env_stats.

std_msgs/Header header        # stamp: time the episode ended; frame_id unused
string agent                  # node name of the agent
uint32 episode                # episode number, 1-based
uint32 steps                  # actions applied in this episode
uint64 total_steps            # actions applied over all episodes since node start
float64 episode_return        # undiscounted sum of rewards of this episode
int32 final_state             # state the episode ended in, 1..n_states
bool policy_converged         # true if the agent's greedy policy is judged converged

uint32 ignored_observations   # observations ignored: stale, invalid, or before env_spec
uint32 resent_observations    # re-sent observations seen again: answered alike, not relearned
