# Static description of the MDP an environment node simulates.
#
# Published once per environment run (latched: TRANSIENT_LOCAL, depth 1), before its first
# observation, so that agents started later learn the size of the state and action spaces.
#
# State numbers follow the paper: states are numbered 1..n_states. Actions are numbered
# 0..n_actions-1.

int32 NO_ACTION = -1      # value of a_star when the model has no skilled action

uint32 incarnation        # the env's run (see Observation); non-zero
string model              # name of the MDP model, e.g. "balance_beam"
uint32 n                  # the model's size parameter (meaning depends on the model; 0: none)
uint32 n_states           # number of states; valid states are 1..n_states
uint32 n_actions          # number of actions; valid actions are 0..n_actions-1
string[] state_labels     # human-readable label of state i at index i-1 (length n_states)
int32 start_state         # state every episode starts in if the start is certain, else -1
int32[] start_states      # the start distribution: its states (ascending) ...
float64[] start_probabilities # ... and their probabilities (same length, sum 1)
int32[] terminal_states   # states that end an episode
int32 a_star              # the skilled action a*, or NO_ACTION (-1) if the model has none
uint32 max_episode_steps  # the env's step limit (0: none); see Observation.truncated
uint32 max_successors     # most distinct next states of any state (0: unknown): a table-size hint
bool accepts_first_action # true (only if the start is certain): a terminal or truncated
                          # observation may also be answered with the first action of the
                          # next episode (see Action)
