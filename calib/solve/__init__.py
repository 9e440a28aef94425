"""Linear algebra shared by the calibrators and the uncertainty: the arrow (Schur) solver."""
