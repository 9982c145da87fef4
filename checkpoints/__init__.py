"""Package data: the shipped checkpoints (commgen-default, commgen-paper), found through importlib.resources."""
