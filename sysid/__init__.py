"""sysid: frequency-domain subspace identification (observability range space extraction)."""
