"""Verification: the cut simulated along a program (scallop, gouge, reach)."""
