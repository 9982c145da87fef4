"""Package data: the shipped checkpoints (commgen-default, commgen-local, commgen-paper, commgen-paper-plan), found through importlib.resources."""
