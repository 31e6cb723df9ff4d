"""``psm`` and ``orpsm`` as :mod:`imupose.estimate` methods (``imupose estimate --method``).

Options (all optional, passed as keywords): ``config`` (a :class:`PSMConfig`),
``limb_lengths`` (``(J-1,)`` mm), ``limb_lengths_file`` (JSON, see
:func:`~imupose.psm.api.load_limb_lengths`), ``device``, and any :class:`PSMConfig`
field by name (e.g. ``num_bins=8``, ``orientation_weight=5.0``). With
``reliability=true`` (what :func:`imupose.estimate.estimate` passes when reliability is
on, the CLI's default) ``orpsm`` scales each IMU limb's orientation term by its per-frame
agreement with a vision-only pass (:mod:`imupose.imu.reliability`; ``reliability_source``
``psm`` (default) or ``triangulate``), or by explicit ``limb_weights`` ``(N, L)``.
Both return ``poses_3d`` and ``drop_reason`` (:mod:`imupose.dropped`).
"""

from __future__ import annotations

import dataclasses

from imupose.errors import ImuposeError
from imupose.estimate import register_method
from imupose.psm.api import PSMConfig, estimate_psm

_FIELDS = {f.name for f in dataclasses.fields(PSMConfig)}


def _run(bundle, heatmaps, use_orientation, config, limb_lengths, limb_lengths_file, device,
         progress, fields, limb_weights=None) -> dict:
    unknown = sorted(set(fields) - _FIELDS)
    if unknown:
        raise ImuposeError(f"psm: unknown option(s) {unknown}; options: {sorted(_FIELDS)}")
    config = dataclasses.replace(config or PSMConfig(), **fields)
    if use_orientation and bundle.limb_dirs is None:
        raise ImuposeError("orpsm needs IMU limb directions: the bundle has no 'limb_dirs' "
                           "(use --method psm)")
    poses, reasons = estimate_psm(bundle, use_orientation, config, limb_lengths,
                                  limb_lengths_file, device, heatmaps=heatmaps,
                                  progress=progress, limb_weights=limb_weights,
                                  return_reasons=True)
    return {"poses_3d": poses, "drop_reason": reasons}


@register_method("psm")
def psm_method(bundle, heatmaps, config=None, limb_lengths=None, limb_lengths_file=None,
               device=None, progress=False, **fields) -> dict:
    """Pictorial structure model with limb-length priors + recursive refinement."""
    return _run(bundle, heatmaps, False, config, limb_lengths, limb_lengths_file, device,
                progress, fields)


@register_method("orpsm")
def orpsm_method(bundle, heatmaps, config=None, limb_lengths=None, limb_lengths_file=None,
                 device=None, progress=False, reliability=False, reliability_source="psm",
                 limb_weights=None, **fields) -> dict:
    """PSM plus the IMU orientation pairwise term on the IMU limbs (ORPSM)."""
    if reliability and limb_weights is None and bundle.limb_dirs is not None:
        from imupose.imu.reliability import bundle_reliability

        base = dataclasses.replace(config or PSMConfig(),
                                   **{k: v for k, v in fields.items() if k in _FIELDS})
        # Vision evidence from the bundle's own heatmaps: fused ones already carry the IMUs.
        limb_weights = bundle_reliability(bundle, reliability_source, psm_config=base,
                                          device=device, progress=progress)
    return _run(bundle, heatmaps, True, config, limb_lengths, limb_lengths_file, device,
                progress, fields, limb_weights)


# Every PSMConfig field is an option of both methods: `imupose estimate -O` types them
# against its annotations (imupose.options.callable_schema).
psm_method.options_dataclass = PSMConfig
orpsm_method.options_dataclass = PSMConfig
