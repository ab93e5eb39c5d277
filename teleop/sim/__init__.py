"""The simulated plant: its dynamics (dynamics.py), its command gate (gate.py), and the two as one
component (plant.py)."""
