"""Configuration of ORN's fusion layer: one frozen dataclass, the one place its defaults live.

Callers start from :class:`FusionConfig` and replace fields by name
(:func:`fusion_config`, e.g. the ``orn`` fuser of :mod:`imupose.pipelines.methods`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from imupose.errors import ImuposeError

MODES = ("cross", "same")
SAMPLINGS = ("bilinear", "nearest")
BACKENDS = ("auto", "torch", "numba")


@dataclass(frozen=True)
class FusionConfig:
    """Parameters of :class:`~imupose.fusion.OrientationFusion` (none of them learnt).

    Attributes:
        lam: weight of the original heatmap, ``out = lam H + (1 - lam) F`` (paper: 0.5).
        depth_min_mm, depth_max_mm: range of the camera-frame depth hypotheses ``z``
            (paper: 0.5 m to 8 m).
        num_depths: ``K`` hypotheses, log-uniform in that range (paper: 100).
        mode: ``"cross"`` averages the linked joint's response over all views (Eq. 3),
            ``"same"`` reads only the source view (Eq. 2).
        root_band_mm: when set and a root depth is given to ``forward``, the hypotheses
            are log-uniform in ``[root - band, root + band]`` (clipped to the range above)
            instead of the whole room; samples with no (finite) root depth keep the room.
        sampling: ``"bilinear"`` (default) or ``"nearest"`` (the released code's choice)
            reading of the linked joint's heatmap.
        source_stride: ``1`` (default) is exact. ``s > 1`` is an *approximation* for speed:
            the fused term is computed at every ``s``-th source pixel in x and y and
            bilinearly interpolated in between (``s^2`` times fewer samples).
        max_chunk_samples: at most this many (ray, depth) samples are projected and read
            at once: bounds peak memory, and keeps a chunk's coordinate planes near the
            cache (2^17 was the fastest of 2^15..2^19 in ``benchmarks/fusion_speed.py``).
            Torch backend only.
        max_num_depths: limit on ``num_depths`` (the depth planes are allocated per
            sample and view before anything is read); raise it to use more.
        backend: how the max-over-depths reads run. ``"torch"``: chunked ``grid_sample``
            (any device). ``"numba"``: the compiled CPU kernel of
            :mod:`imupose.fusion._numba_kernel` (``pip install 'imupose[fast]'``); an
            error when numba is missing or the heatmaps are not on the CPU. ``"auto"``
            (default): numba for CPU tensors when it imports, torch otherwise. Both give
            the same values (to rounding) and gradients.
    """

    lam: float = 0.5
    depth_min_mm: float = 500.0
    depth_max_mm: float = 8000.0
    num_depths: int = 100
    mode: str = "cross"
    root_band_mm: float | None = None
    sampling: str = "bilinear"
    source_stride: int = 1
    max_chunk_samples: int = 1 << 17
    backend: str = "auto"
    max_num_depths: int = 4096

    def __post_init__(self) -> None:
        if not 0.0 <= self.lam <= 1.0:
            raise ImuposeError(f"FusionConfig.lam: expected a value in [0, 1], got {self.lam}")
        if not 0.0 < self.depth_min_mm < self.depth_max_mm:
            raise ImuposeError(
                "FusionConfig: expected 0 < depth_min_mm < depth_max_mm, got "
                f"{self.depth_min_mm}, {self.depth_max_mm}"
            )
        if int(self.num_depths) < 1:
            raise ImuposeError(f"FusionConfig.num_depths: expected >= 1, got {self.num_depths}")
        if int(self.num_depths) > int(self.max_num_depths):
            raise ImuposeError(
                f"FusionConfig.num_depths = {self.num_depths} is above max_num_depths = "
                f"{self.max_num_depths} (the paper uses 100); raise the limit "
                "(--fuse-option max_num_depths=...) to use more")
        if self.mode not in MODES:
            raise ImuposeError(f"FusionConfig.mode: expected one of {MODES}, got {self.mode!r}")
        if self.sampling not in SAMPLINGS:
            raise ImuposeError(
                f"FusionConfig.sampling: expected one of {SAMPLINGS}, got {self.sampling!r}"
            )
        if self.root_band_mm is not None and not self.root_band_mm > 0:
            raise ImuposeError(
                f"FusionConfig.root_band_mm: expected None or > 0, got {self.root_band_mm}"
            )
        if int(self.source_stride) < 1:
            raise ImuposeError(
                f"FusionConfig.source_stride: expected >= 1, got {self.source_stride}"
            )
        if self.backend not in BACKENDS:
            raise ImuposeError(
                f"FusionConfig.backend: expected one of {BACKENDS}, got {self.backend!r}"
            )
        if int(self.max_chunk_samples) < 1:
            raise ImuposeError("FusionConfig.max_chunk_samples: expected >= 1")


def fusion_config(config: FusionConfig | None = None, **fields) -> FusionConfig:
    """``config`` (default: the defaults above) with ``fields`` replaced by name, e.g.
    ``fusion_config(lam=0.3)``; an unknown name is an error listing the valid ones."""
    names = {f.name for f in dataclasses.fields(FusionConfig)}
    unknown = sorted(set(fields) - names)
    if unknown:
        raise ImuposeError(f"fusion: unknown option(s) {unknown}; options: {sorted(names)}")
    return dataclasses.replace(config or FusionConfig(), **fields)
