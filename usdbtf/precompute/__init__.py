"""Per-direction precomputation (paper 3.2.1): primary hits, variance shadow maps and the VMF."""
