"""Camera + radar: a forward ADAS camera fused with a long-range radar.

Radar (Continental ARS 408-21 datasheet, the radar of nuScenes, as recalled;
check the current datasheet before relying on it): range 0.2-250 m, distance
accuracy +-0.40 m far / +-0.10 m near, azimuth accuracy +-0.1 deg far, +-0.3
to +-1 deg near; field of view +-9 deg far, +-45 deg near. Fused with a camera
the bearing comes from the camera (~0.1 deg per pixel for a 1920 px wide,
~100 deg camera), so: range std 0.25 m + 0.5 % of d (radar), bearing std
0.2 deg, field of view 100 deg (the camera's; radar alone sees less).
Heading comes from the camera's 3D box and the track (assumption: 5 deg, as
published monocular 3D detectors' orientation errors on KITTI are a few
degrees), size from the camera (10 %). Detection: half the objects are
detected at 120 m (radar's returns thin out; assumption between the datasheet's
far range and the camera's resolution), 97 % close by; radar clutter adds
~0.2 spurious tracks per frame (assumption); id switches every 10 s
(assumption, typical of tracking-by-detection on nuScenes); 1 frame latency
(camera/radar time alignment, assumption).

Cost (assumption): radar ~ USD 1,500 plus camera and logging computer
~ USD 1,500; an ordinary driver ~ USD 30 per hour.
"""

PROFILE = {
    "fov_deg": 100.0,
    "latency_frames": 1,
    "range_std_m": 0.25,
    "range_std_per_m": 0.005,
    "bearing_std_deg": 0.2,
    "error_correlation": 0.5,
    "heading_std_deg": 5.0,
    "size_std_fraction": 0.10,
    "detect_half_range_m": 120.0,
    "detect_softness_m": 15.0,
    "detect_max_prob": 0.97,
    "fragment_frames": 100,
    "false_positives_per_frame": 0.2,
    "false_positive_range_m": 80.0,
    "false_positive_lifetime_frames": 3,
}

COST = {"sensor_usd_per_vehicle": 3_000.0, "driving_usd_per_hour": 30.0}
