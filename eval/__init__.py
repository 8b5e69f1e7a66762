"""Evaluation: pose errors, matching and scoring protocols (BOP19/BOP24, YCB-V AUC, NOCS), loaders, reports."""
