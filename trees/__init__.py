"""py_trees mission trees built on ``drivers`` and ``planning``."""
