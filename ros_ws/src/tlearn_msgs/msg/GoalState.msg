# The T-learner's current goal state for one state, from its T-table.
#
# goal_state is argmax over observed successors s' of T(state, s'), the lowest-numbered one
# on a tie: before any reward (all T values 0) it is the lowest seen successor, value 0.
# Before any successor of state has been observed, goal_state is NO_STATE, t_value 0 and
# successors is empty.
# States are numbered 1..n_states (see EnvSpec).

int32 NO_STATE = -1         # goal_state when no successor of state was observed yet

std_msgs/Header header      # stamp: time the goal state was computed; frame_id unused
uint32 episode              # episode of the observation this answers (1-based)
uint32 step                 # step of the observation this answers
int32 state                 # the state the goal is for, 1..n_states
int32 goal_state            # argmax_s' T(state, s') over observed successors, or NO_STATE
float64 t_value             # T(state, goal_state); 0 if goal_state is NO_STATE
int32[] successors          # observed successor states s' of state
float64[] successor_values  # T(state, s') for each entry of successors (same length)
