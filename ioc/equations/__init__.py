"""The equations on the statistics: Bellman window and utility rows, optimality, identifiability, influence."""
