"""Evaluation: the protocol, controllers, runner and the flow-influence diagnostic."""

# Split-sized arrays the influence diagnostic holds at once on the dense path: the real split, its time
# mean and one other variant (each variant is dropped before the next is built). ``make_flow`` takes the
# block pool when these do not fit flow.dense_max_mb; there a steady variant costs one snapshot's
# blocks. Here, not in influence.py, so that the workflow can size the job without importing the stage.
INFLUENCE_DENSE_COPIES = 3
