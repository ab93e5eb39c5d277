"""``teleop demo``: the four processes' plan (pure) and their run under one supervisor."""
