"""The precompute stage (paper 3.2.1): per direction the primary hits, the variance shadow map and the
VMF slice, then the network of points; run.py drives it and hands shading a Precomputed."""
