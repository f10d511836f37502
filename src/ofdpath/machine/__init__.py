"""The machine: cutter location, tool axis, kinematics, G-code and machining time."""
