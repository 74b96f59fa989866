"""An invertible optoelectronic model of the skin's modules: force -> four 12-bit counts and back.

Each module is a rigid cap on an elastic layer over four reflective emitter/detector
pairs in a 2 x 2 arrangement (pair ``j = 2 * py + px``, ``px, py`` in {0, 1}: pair 0 at
-x/-y, 1 at +x/-y, 2 at -x/+y, 3 at +x/+y of the module centre, in the skin frame).

Mechanics (linear elastic layer, small deformation). A force ``F = (Fx, Fy, Fz)`` in
newtons on the cap compresses the layer above pair ``j`` by::

    delta_j = -Fz / k_n + c_t * (sx_j * Fx + sy_j * Fy)        (sx_j, sy_j = +-1)

``-Fz / k_n``: a pressing load (``Fz < 0``, the object pushes back into the skin along
-z) compresses all four pairs alike. ``c_t``: a shear load on the top of the cap tips
it, compressing the pairs on the side the shear points to and relieving the opposite
ones by the same amount, so opposite pairs change in opposite directions.

Optics. Each pair works on the near side of a reflective sensor's response, where the
detected light grows with the gap ``d`` between the pair and the cap's reflective
underside and saturates for large gaps (the emitter cone and the detector's field of
view overlap more as the reflector moves away)::

    d_j = d0 - delta_j,    counts_j = offset_j + gain_j * (1 - exp(-d_j / lambda))

then Gaussian noise (simulated device only), rounding, and clipping to [0, 4095].
Pressing therefore lowers all four counts; shear lowers two and raises two.

Inverse. On the unsaturated range (0 < counts < 4095, gap > 0) every step inverts in
closed form: ``d_j = -lambda ln(1 - (counts_j - offset_j) / gain_j)``, and the four
compressions give the force by the pseudo-inverse of the 4 x 3 compliance matrix
(exact for counts the forward model produced, least-squares for measured ones).

Per-module variation (from a seed): gain +-10 %, offset +-100 counts (per pair),
normal stiffness and tipping compliance +-10 % (per module).

Nominal values: rest gap d0 = 1.0 mm, lambda = 0.8 mm, k_n = 16.7 kN/m (10 N compresses
0.6 mm), c_t = 50 um/N (3 N of shear moves a pair by 0.15 mm), gain 3600 counts,
offset 300 counts: about 2870 counts at rest, 1680 at 10 N normal. Full scale per
module: 10 N normal, 3 N shear per axis; inside it no pair saturates or bottoms out.
Not modelled: hysteresis and creep of the elastomer, crosstalk between modules,
temperature (the simulated device adds a separate slow drift), ambient light.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.skin.base import COUNTS_MAX, N_CHANNELS, N_MODULES

FULL_SCALE_NORMAL_N = 10.0  # per module, pressing (Fz = -10 N)
FULL_SCALE_SHEAR_N = 3.0  # per module, per shear axis
REST_GAP_M = 1.0e-3
LIGHT_DECAY_M = 0.8e-3
NORMAL_STIFFNESS_N_PER_M = FULL_SCALE_NORMAL_N / 0.6e-3
TIP_COMPLIANCE_M_PER_N = 0.15e-3 / FULL_SCALE_SHEAR_N
NOMINAL_GAIN_COUNTS = 3600.0
NOMINAL_OFFSET_COUNTS = 300.0

PAIR_SIGNS = np.array([[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]])  # (sx_j, sy_j)


@dataclass(eq=False)
class OptoelectronicModel:
    """Per-module model parameters; use :meth:`from_seed` or :meth:`nominal`.

    Also a :class:`~drivers.skin.base.ForceCalibration` (it has ``serial_number`` and
    ``counts_to_force``): the simulated device uses it as its on-board calibration.

    Attributes
    ----------
    gain, offset : (36, 4) counts
    normal_stiffness : (36,) N/m
    tip_compliance : (36,) m/N
    rest_gap, light_decay : m
    """

    gain: np.ndarray
    offset: np.ndarray
    normal_stiffness: np.ndarray
    tip_compliance: np.ndarray
    rest_gap: float = REST_GAP_M
    light_decay: float = LIGHT_DECAY_M
    serial_number: str = ""

    @classmethod
    def nominal(cls, serial_number: str = "") -> OptoelectronicModel:
        return cls(
            gain=np.full((N_MODULES, N_CHANNELS), NOMINAL_GAIN_COUNTS),
            offset=np.full((N_MODULES, N_CHANNELS), NOMINAL_OFFSET_COUNTS),
            normal_stiffness=np.full(N_MODULES, NORMAL_STIFFNESS_N_PER_M),
            tip_compliance=np.full(N_MODULES, TIP_COMPLIANCE_M_PER_N),
            serial_number=serial_number,
        )

    @classmethod
    def from_seed(cls, seed: int, serial_number: str = "") -> OptoelectronicModel:
        """A module set with manufacturing variation drawn from ``seed`` (same seed, same skin)."""
        rng = np.random.default_rng(seed)
        return cls(
            gain=NOMINAL_GAIN_COUNTS * rng.uniform(0.9, 1.1, (N_MODULES, N_CHANNELS)),
            offset=NOMINAL_OFFSET_COUNTS + rng.uniform(-100.0, 100.0, (N_MODULES, N_CHANNELS)),
            normal_stiffness=NORMAL_STIFFNESS_N_PER_M * rng.uniform(0.9, 1.1, N_MODULES),
            tip_compliance=TIP_COMPLIANCE_M_PER_N * rng.uniform(0.9, 1.1, N_MODULES),
            serial_number=serial_number,
        )

    # compliance matrices: compression (36, 4) = A (36, 4, 3) @ force (36, 3)
    def compliance(self) -> np.ndarray:
        A = np.empty((N_MODULES, N_CHANNELS, 3))
        A[:, :, 0] = self.tip_compliance[:, None] * PAIR_SIGNS[None, :, 0]
        A[:, :, 1] = self.tip_compliance[:, None] * PAIR_SIGNS[None, :, 1]
        A[:, :, 2] = -1.0 / self.normal_stiffness[:, None]
        return A

    def _pinv(self) -> np.ndarray:
        cached = self.__dict__.get("_pinv_cache")
        if cached is None:
            cached = np.linalg.pinv(self.compliance())  # (36, 3, 4)
            self.__dict__["_pinv_cache"] = cached
        return cached

    def compression(self, forces: np.ndarray) -> np.ndarray:
        """Layer compression ``(..., 36, 4)`` metres above each pair for forces ``(..., 36, 3)`` newtons."""
        return np.einsum("mjk,...mk->...mj", self.compliance(), np.asarray(forces, dtype=np.float64))

    def force_to_counts(self, forces: np.ndarray, *, quantize: bool = True) -> np.ndarray:
        """Counts for module forces ``(..., 36, 3)`` N (skin frame); uint16 when ``quantize`` else float64.

        Unquantized counts are the exact model output, not clipped; quantized counts
        are rounded and saturate at 0 and 4095 like the ADC.
        """
        gap = np.maximum(self.rest_gap - self.compression(forces), 0.0)  # the cap bottoms out at zero gap
        counts = self.offset + self.gain * -np.expm1(-gap / self.light_decay)
        if not quantize:
            return counts
        return np.clip(np.rint(counts), 0, COUNTS_MAX).astype(np.uint16)

    def counts_to_force(self, counts: np.ndarray) -> np.ndarray:
        """Forces ``(..., 36, 3)`` newtons from counts ``(..., 36, 4)``: the exact inverse on the unsaturated range.

        Saturated or out-of-model counts are clipped to the model's domain first, so
        the result stays finite (use :meth:`saturated` to know which modules).
        """
        counts = np.asarray(counts, dtype=np.float64)
        light = (counts - self.offset) / self.gain
        light = np.clip(light, 1e-12, 1.0 - 1e-12)
        gap = -self.light_decay * np.log1p(-light)
        compression = self.rest_gap - gap
        return np.einsum("mkj,...mj->...mk", self._pinv(), compression)

    def saturated(self, counts: np.ndarray) -> np.ndarray:
        """``(..., 36)`` bool: a module has a channel at 0 or 4095 (its force is not trustworthy)."""
        counts = np.asarray(counts)
        return np.any((counts <= 0) | (counts >= COUNTS_MAX), axis=-1)

    def rest_counts(self) -> np.ndarray:
        """Counts with no load, ``(36, 4)`` float64."""
        return self.force_to_counts(np.zeros((N_MODULES, 3)), quantize=False)
