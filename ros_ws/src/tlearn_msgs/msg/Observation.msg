# What the environment reports after a reset and after each applied action (the whole
# lock-step protocol for env authors: docs/protocol.md).
#
# At step 0 (right after a reset) state is the start state, reward is 0 and
# previous_state/action are NO_STATE/NO_ACTION. Every applied action increases step by 1.
# When an agent answers a terminal observation with the first action of the next episode
# (see Action), that episode's step-0 observation is not published: its first observation
# is step 1, with previous_state the start state.
# (incarnation, episode, step) identifies an observation; a re-send repeats all three and the
# content (the stamp may be fresh: it never identifies). Other content under an identity
# taken is ignored as invalid. A truncated observation ends the episode at the env's step
# limit: its state is not terminal (the learner bootstraps), but it is answered as a terminal
# one; if terminal is true, truncated is ignored. States are numbered 1..n_states; actions
# 0..n_actions-1 (see EnvSpec).

int32 NO_STATE = -1     # previous_state at step 0 (there is no previous state)
int32 NO_ACTION = -1    # action at step 0 (no action was applied yet)

std_msgs/Header header  # stamp: time the observation was made; frame_id unused
uint32 incarnation      # the env's run: non-zero, drawn at env start (a restarted env draws another)
uint32 episode          # episode number, 1-based
uint32 step             # actions applied in this episode so far (0 at the start)
int32 state             # current state, 1..n_states
float64 reward          # reward of the transition into state (0 at step 0)
bool terminal           # true if state is terminal: the episode has ended
bool truncated          # the episode was cut by the env's step limit here (state not terminal)
int32 previous_state    # state before the last action (NO_STATE at step 0)
int32 action            # action applied to reach state (NO_ACTION at step 0)
