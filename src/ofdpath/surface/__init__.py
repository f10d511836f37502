"""The surface: reading and intake, curvature, harmonic flattening and its solver, point location."""
