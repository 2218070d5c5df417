# The optimal policy of an env's model, for agents to judge convergence by.
#
# Latched (TRANSIENT_LOCAL, depth 1) on topic convergence_reference beside env_spec;
# published only by envs that know their model (optional). It may arrive after env_spec.
# States are numbered 1..n_states; actions 0..n_actions-1 (see EnvSpec).

std_msgs/Header header          # stamp: time of publishing; frame_id unused
uint32 incarnation              # the env's run (see EnvSpec)
float64 gamma                   # the discount the optimal policy is for
uint32 n_actions                # actions per state (as in EnvSpec)
int32[] check_states            # states where the greedy policy is checked
bool[] optimal_actions          # row-major len(check_states) x n_actions: action is optimal there
int32 shift_state               # state of the behaviour shift, -1: none
int32 shift_to                  # successor the shift is towards (-1: none)
int32 shift_alternative         # successor the shift is away from (-1: none)
bool[] shift_to_actions         # n_actions mask: actions leading to shift_to (empty: none)
bool[] shift_alternative_actions # n_actions mask: actions leading to shift_alternative
uint32 skill_shift              # the env's skill_shift this reference is for (0: none)
uint32 from_episode             # the episode from which this reference holds (0: from the start)
