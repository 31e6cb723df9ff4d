"""Making calibrations: intrinsics from boards, extrinsics from boards or from a person."""
