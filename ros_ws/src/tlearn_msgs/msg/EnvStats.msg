# What an environment node has done since it started: published once a second on env_stats.
#
# Every answer that was not applied is counted under one kind: stale (for an older episode
# or step), future (for a newer one), out_of_range (action not in 0..n_actions-1),
# not_end_of_episode (a terminal observation answered with an action), other_agent (a
# second agent answering within an episode), wrong_size (batch: not one action per copy).

std_msgs/Header header     # stamp: time of the report; frame_id unused
uint32 copies              # env copies in this node (1, or batch:=K)
uint32 episode             # current episode (of copy 0)
uint32 step                # current step (of copy 0)
uint64 applied_steps       # actions applied, over all copies
uint64 episodes_started    # episodes started, over all copies
uint64 resent              # observations (or rounds) sent again after resend_period
string[] ignored_kinds     # kinds of answers ignored so far (see above)
uint64[] ignored_counts    # how many of each kind (same length as ignored_kinds)
uint32 skill_shift         # the skill_shift seed of the world the current episode runs in (0: none)
uint64 skill_shifts        # changes of skill_shift applied since the start (at an episode's start)
