"""Scoring protocols: errors -> matching -> scores, as separate stages (BOP19/BOP24, ADD(-S), YCB-V AUC, NOCS)."""
