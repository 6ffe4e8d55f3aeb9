"""Real-time controller and the crane model it uses (issues 3 and 5)."""
