"""Single dashcam: one wide forward camera and a monocular 3D detector.

Monocular depth from an object's image height h of a known real height H:
Z = f H / h, so a height error s_h gives a depth error Z^2 s_h / (f H),
quadratic in distance. For a 1920 px wide, 130 deg dashcam f = 960 / tan(65
deg) ~ 450 px; a car H = 1.5 m; s_h ~ 1.5 px (assumption): 2.2 mm per m^2,
0.9 m at 20 m, 3.6 m at 40 m, in line with the depth errors of monocular 3D
detectors on KITTI, which grow quickly with distance and dominate their
localisation error (Ma et al., "Delving into Localization Errors for
Monocular 3D Object Detection", CVPR 2021). Most of the depth error is a
per-object bias (a wrong size prior persists along a track): correlation 0.7
(assumption). Bearing std 0.15 deg (a pixel), heading 10 deg, size 15 %
(assumptions: monocular orientation and size errors are larger than
stereo's). Detection halves at 50 m (assumption: cars ~ 13 px tall there),
90 % close by (motion blur, night, glare), id switches every 3 s, 0.2 spurious
tracks per frame (assumptions); 2 frames latency: a consumer dashcam's clock
is not synchronised with the GNSS pose (assumption, 100-200 ms offsets).

Cost (assumption): a dashcam with its logging ~ USD 200; fitted to vehicles
that drive anyway (ride-hailing, delivery), paid ~ USD 2 per hour of data.
"""

PROFILE = {
    "fov_deg": 130.0,
    "latency_frames": 2,
    "range_std_m": 0.2,
    "range_std_per_m2": 0.0022,
    "bearing_std_deg": 0.15,
    "error_correlation": 0.7,
    "heading_std_deg": 10.0,
    "size_std_fraction": 0.15,
    "detect_half_range_m": 50.0,
    "detect_softness_m": 8.0,
    "detect_max_prob": 0.9,
    "fragment_frames": 30,
    "false_positives_per_frame": 0.2,
    "false_positive_range_m": 50.0,
    "false_positive_lifetime_frames": 3,
}

COST = {"sensor_usd_per_vehicle": 200.0, "driving_usd_per_hour": 2.0}
