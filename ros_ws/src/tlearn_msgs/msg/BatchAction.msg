# The answers of K learners to one BatchObservation round (learner node with batch:=K).

int32 END_OF_EPISODE = -1  # the answer for a copy at a terminal state

uint32 round      # the BatchObservation round this answers
int32[] action    # per copy: action 0..n_actions-1, or END_OF_EPISODE at a terminal state
string agent      # node name of the sending agent
