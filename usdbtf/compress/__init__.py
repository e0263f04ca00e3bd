"""Compression of a raw BTF: by default a Tucker transform (one view and one light basis for the
whole BTF, a quantised core per texel: tucker.py); or the paper's (3.4) per-texel NMF with an
SVD-chosen rank and PCA across texels.

tucker.py (the Tucker transform), nmf.py (per-texel factorisation and rank rule), pca.py (bases
and components), nmf_pca.py (the paper's method, pass by pass), stream.py (compress_store: the
method the settings name), levels.py and blocks.py (what every method shares), report.py (what
every method ends with), checkpoint.py (the Tucker passes' progress on disk, which a resumed
compression continues); the files on disk and their decoder are
usdbtf.formats.compressed, the settings usdbtf.core.compress_settings.

One error target: by default max_relative_rmse, the RMSE relative to the BTF's RMS value measured
on the level-normalised square roots of the BTF (every texel, view and light brought to one level
by a power of two; decoders square), so that it means the same on a dark tile, a dark texel, a
shadow or a grazing light as on a bright one; or an absolute max_rmse (on the values themselves).
Each texel's NMF rank is the smallest whose SVD tail fits its share of the
target (or the paper's eq. 3, when a beta is given); the PCA spends what the NMF left, checked
against the raw values when encoding (nmf_pca.py). The Tucker transform knows its error exactly on
its cores (orthonormal bases) and spends it on one quantisation step.
"""

from usdbtf.compress.stream import compress_store
from usdbtf.core.compress_settings import CompressSettings
from usdbtf.formats.compressed import CompressedBTF

__all__ = ["CompressSettings", "CompressedBTF", "compress_store"]
