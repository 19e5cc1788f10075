"""SymVDSAC: SAC with (symmetric) teacher distillation; filled in by the SymVDSAC owner."""
