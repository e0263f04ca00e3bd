"""What stored coefficients cost: their order-0 entropy, the measure by which quantisation must
earn its error (both compression methods quantise only where it pays)."""

from __future__ import annotations

import numpy as np

# A quantisation step is used only if it makes the coefficient maps' entropy at least this much
# smaller than the same coefficients unquantised: on simple data (a flat plane) it would spend the
# error budget and save nothing.
QUANTISE_MIN_GAIN = 0.05


def entropy_bits(maps: np.ndarray) -> float:
    """Order-0 entropy of (T, N) stored coefficients, channel by channel, in bits: what an entropy
    coder needs at least."""
    bits = 0.0
    for channel in maps.T:
        _, counts = np.unique(channel, return_counts=True)
        p = counts / len(channel)
        bits -= float(len(channel) * np.sum(p * np.log2(p)))
    return bits


def quantising_pays(exact_bits: float, quantised_bits: float) -> bool:
    """Whether quantised coefficients' entropy is QUANTISE_MIN_GAIN under the exact ones'."""
    return quantised_bits < (1 - QUANTISE_MIN_GAIN) * exact_bits
