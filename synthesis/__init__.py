"""synthesis: H2 / H-infinity controller synthesis by LMIs, verification and export."""
