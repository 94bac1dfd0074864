"""AV lidar suite: the perception the logs were recorded with (the identity).

Lyft Level 5's data-collection cars carried a roof lidar suite with cameras and
radars all around (Houston et al., "One Thousand and One Hours: Self-driving
Motion Prediction Dataset", CoRL 2020, Sec. 3); their tracks are the logs'
AV-grade input, so this profile changes nothing.

Cost (an assumption, order of magnitude): a multi-lidar roof suite with
cameras, radars and on-board compute was commonly reported around USD 100k per
vehicle at the time of the study (e.g. a Velodyne HDL-64E alone listed near
USD 75k); driving with a trained safety operator, fleet operations and vehicle
costs ~ USD 60 per hour (assumption: an operator's wage plus vehicle costs).
"""

PROFILE = {}

COST = {"sensor_usd_per_vehicle": 100_000.0, "driving_usd_per_hour": 60.0}
