"""The planner: stage products, realise, settle and the candidate search; the only place where
stages meet."""
