"""Stereo camera: a forward stereo pair, depth from disparity.

Depth Z = b f / disparity, so a disparity error s gives a depth error
Z^2 s / (b f), quadratic in distance. The KITTI rig's constants (Geiger et al.,
"Are we ready for autonomous driving? The KITTI vision benchmark suite", CVPR
2012): baseline 0.54 m, focal length ~721 px; sub-pixel matching with a
disparity error std of 0.5 px (assumption; good stereo matchers reach a few
tenths of a pixel on KITTI 2015 where they match, larger at object edges).
That is 1.3 mm per m^2: 0.5 m at 20 m, 2 m at 40 m. Field of view 90 deg
(KITTI's colour cameras), bearing std 0.1 deg (a pixel), heading 8 deg and size
10 % (assumptions, stereo 3D boxes are better than monocular ones). Detection
halves at 70 m (assumption: ~25 px tall cars, where KITTI's "hard" cases
begin), id switches every 5 s, 1 frame latency, 0.1 spurious tracks per frame
(assumptions).

Cost (assumption): an automotive stereo camera and logging computer
~ USD 1,500; an ordinary driver ~ USD 30 per hour.
"""

PROFILE = {
    "fov_deg": 90.0,
    "latency_frames": 1,
    "stereo_baseline_m": 0.54,
    "stereo_focal_px": 721.0,
    "stereo_disparity_std_px": 0.5,
    "range_std_m": 0.1,
    "bearing_std_deg": 0.1,
    "error_correlation": 0.5,
    "heading_std_deg": 8.0,
    "size_std_fraction": 0.10,
    "detect_half_range_m": 70.0,
    "detect_softness_m": 10.0,
    "detect_max_prob": 0.95,
    "fragment_frames": 50,
    "false_positives_per_frame": 0.1,
    "false_positive_range_m": 50.0,
    "false_positive_lifetime_frames": 3,
}

COST = {"sensor_usd_per_vehicle": 1_500.0, "driving_usd_per_hour": 30.0}
