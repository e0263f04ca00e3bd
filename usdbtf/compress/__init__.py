"""Compression of a raw BTF (paper 3.4): per-texel NMF with an SVD-chosen rank, PCA across texels.

nmf.py (per-texel factorisation and rank rule), pca.py (bases and components), stream.py (the
streaming driver), format.py (the files on disk and the decoder), settings.py (CompressSettings).
"""

from .format import CompressedBTF
from .settings import CompressSettings
from .stream import compress_store

__all__ = ["CompressSettings", "CompressedBTF", "compress_store"]
