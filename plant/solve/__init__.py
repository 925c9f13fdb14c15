"""Solving the circuit: the fixed-step integrator, the batch runner, the reference solver and the
initial state."""

from plant.declare import Declaration, Param

DECLARATION = Declaration(
    "solve",
    params=(  # of the fixed-step integrator (plant.solve.integrator)
        Param("integrator.step", "ms", 1e-3, 0.01, 5.0),
        Param("integrator.newton_tolerance", "-", 1.0, 1e-12, 1e-2),
        Param("integrator.max_newton", "-", 1.0, 1.0, 20.0, count=True),
    ),
)
