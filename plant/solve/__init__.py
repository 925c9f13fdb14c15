"""Solving the circuit: the fixed-step integrator, the batch runner, the reference solver and the
initial state."""
