# Summary an agent publishes at the end of each episode (terminal or truncated).
#
# Published TRANSIENT_LOCAL, keep last 1000: a subscriber with that QoS that comes late still
# gets the last 1000. policy_converged is judged against the env's ConvergenceReference;
# without one it is UNKNOWN. The fault counters are counted since node start, not per
# episode. What the env ignored is in its env_stats.

std_msgs/Header header        # stamp: time the episode ended; frame_id unused
string agent                  # node name of the agent
uint32 episode                # episode number, 1-based
uint32 steps                  # actions applied in this episode
uint64 total_steps            # actions applied over all episodes since node start
float64 episode_return        # undiscounted sum of rewards of this episode
int32 final_state             # state the episode ended in, 1..n_states
string CONVERGED="true"       # policy_converged values
string NOT_CONVERGED="false"
string UNKNOWN="unknown"      # no convergence reference from the env
string policy_converged       # CONVERGED, NOT_CONVERGED or UNKNOWN: greedy policy vs reference
bool truncated                # the episode was cut by the env's step limit

uint32 ignored_observations   # observations ignored: stale, invalid, before env_spec, or
                              # from a publisher other than the env served
uint32 resent_observations    # re-sent observations seen again: answered alike, not relearned
