"""Graphs: topology, Lemma 1, the closed-loop builder, scenarios and the CLI."""
