"""Analysis of cages and deformations: cage checks, distortion statistics, plots."""
