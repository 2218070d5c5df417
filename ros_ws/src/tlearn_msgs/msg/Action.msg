# An agent's choice of action in answer to one Observation.
#
# episode and step identify the observation answered, so the environment can ignore
# stale or duplicate actions. Actions are numbered 0..n_actions-1 (see EnvSpec).
# A terminal or truncated observation is answered too, with END_OF_EPISODE: it tells the
# environment the agent has learned from the last transition, and the environment starts the
# next episode (it never applies an action answered to a truncated step).
# If EnvSpec.accepts_first_action is true, the answer may instead be the first action of the
# next episode: episode + 1, step 0, an action from start_state (every episode starts
# there). The environment then starts that episode and applies the action at once, saving a
# round trip: its step-0 observation is never published. See docs/protocol.md.

int32 END_OF_EPISODE = -1  # the action that answers a terminal or truncated observation

uint32 episode   # episode of the observation this action answers (1-based)
uint32 step      # step of the observation this action answers
int32 action     # chosen action, 0..n_actions-1, or END_OF_EPISODE
string agent     # node name of the sending agent
