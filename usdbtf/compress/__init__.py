"""Compression of a raw BTF (paper 3.4): per-texel NMF with an SVD-chosen rank, PCA across texels.

nmf.py (per-texel factorisation and rank rule), pca.py (bases and components), stream.py (the
streaming driver), format.py (the files on disk and the decoder), settings.py (CompressSettings).

Two settings: beta picks each texel's NMF rank (paper eq. 3); max_rmse is the one error target, the
total RMSE against the raw BTF. The PCA spends only what the NMF left of it,
sqrt(max_rmse^2 - nmf_rmse^2), checked against the raw values when encoding (stream.py).
"""

from .format import CompressedBTF
from .settings import CompressSettings
from .stream import compress_store

__all__ = ["CompressSettings", "CompressedBTF", "compress_store"]
