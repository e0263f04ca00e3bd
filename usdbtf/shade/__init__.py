"""The shade stage (paper 3.2.2): every (view, light) pair's direct light through the variance shadow
maps, and the interreflections through the network of points; run.py drives it over view groups."""
