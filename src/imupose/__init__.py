"""imupose: 3D human pose from calibrated multi-view cameras and wearable IMUs.

Implements ORN (IMU-guided heatmap fusion) and ORPSM (pictorial structures with IMU
orientation priors) from Zhang et al., CVPR 2020. The conventions (units, frames, shapes)
and the file formats are in the repository's ``docs/design.md``.

The public API is importable from here. Besides the errors and skeletons, every name is
loaded on first use (PEP 562 ``__getattr__``): ``import imupose`` does not import torch,
and no module of the package imports these names from here, so no import cycle starts
here::

    import imupose

    bundle = imupose.load_bundle("bundle.npz")
    result = imupose.estimate(bundle, "orpsm")  # an Estimate: .poses_3d (N, J, 3) world mm
    imupose.save_estimate("orpsm.npz", result)
"""

from imupose._lazy import lazy_face
from imupose.errors import ImuposeError, InputFileError, ShapeError
from imupose.skeleton import H36M17, SKELETONS, TOTALCAPTURE16, Skeleton, get_skeleton

# A literal: pyproject.toml reads it without importing the package (setuptools' ``attr``).
__version__ = "0.1.0"

# name -> the module that defines it (or its package's re-export), imported on first use.
_LAZY: dict[str, str] = {
    # formats: the bundle (heatmaps + rig + IMUs of one sequence)
    "Bundle": "imupose.formats.bundle",
    "load_bundle": "imupose.formats.bundle",
    "save_bundle": "imupose.formats.bundle",
    "read_calibration": "imupose.formats.calibration",
    "ImuRecording": "imupose.formats.imu",
    "read_imu": "imupose.formats.imu",
    # geometry and the algorithms
    "Rig": "imupose.geometry.rig",
    "Camera": "imupose.geometry",
    "LimbDirections": "imupose.imu",
    "triangulate": "imupose.geometry",
    "FusionConfig": "imupose.fusion",
    "OrientationFusion": "imupose.fusion",
    "PSMConfig": "imupose.psm",
    "load_model": "imupose.models.checkpoint",
    # pipelines and the synthetic world
    "estimate": "imupose.pipelines.estimate",
    "DemoConfig": "imupose.pipelines.demo",
    "run_demo": "imupose.pipelines.demo",
    "SceneConfig": "imupose.synthetic.scene",
    "build_synthetic_dataset": "imupose.synthetic.scene",
    # the estimate file and its scoring
    "Estimate": "imupose.formats.estimate_file",
    "load_estimate": "imupose.formats.estimate_file",
    "save_estimate": "imupose.formats.estimate_file",
    "MaskPolicy": "imupose.evaluation",
    "evaluate": "imupose.evaluation",
}

__all__ = [
    "H36M17",
    "SKELETONS",
    "TOTALCAPTURE16",
    "ImuposeError",
    "InputFileError",
    "ShapeError",
    "Skeleton",
    "get_skeleton",
    *_LAZY,
]


__getattr__, __dir__ = lazy_face(__name__, _LAZY, globals())
