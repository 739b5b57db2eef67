"""Analyses of a built system: noise budgets, controllability and observability."""
