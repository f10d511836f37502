"""The field: optimal feed directions, the orientation field in the parameter plane, moment
invariants and the detection map."""
