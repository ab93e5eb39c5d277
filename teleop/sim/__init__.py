"""The simulated plant and the exact transport delay, in simulated time."""
