"""Package data: the shipped scenario files, found through importlib.resources."""
