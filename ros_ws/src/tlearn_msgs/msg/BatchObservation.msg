# K independent copies of one environment, observed together (env node with batch:=K).
#
# One lock-step round: the env publishes the observations of all K copies; one BatchAction
# answering the same round moves every copy on. Per copy the fields mean what they mean in
# Observation (index k is copy k). States are numbered 1..n_states; actions 0..n_actions-1.

std_msgs/Header header   # stamp: time of the round; frame_id unused
uint32 incarnation       # the env's run (see Observation): with round it identifies the round
uint32 round             # lock-step round, 1-based, +1 each time the env moves on
uint32[] episode         # per copy: episode number, 1-based
uint32[] step            # per copy: actions applied in this episode so far
int32[] state            # per copy: current state, 1..n_states
float64[] reward         # per copy: reward of the transition into state (0 at step 0)
bool[] terminal          # per copy: state is terminal; the copy's next answer ends the episode
bool[] truncated         # per copy: the episode was cut by the step limit (answered as terminal)
int32[] previous_state   # per copy: state before the last action (-1 at step 0)
int32[] action           # per copy: action applied to reach state (-1 at step 0)
