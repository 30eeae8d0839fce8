"""Topic names of the balloon graph, defined once (docs/architecture.md has the diagram)."""

__all__ = [
    "ACTUATOR_COMMAND",
    "ACTUATOR_STATE",
    "ALL_TOPICS",
    "ARBITER_PROGRESS",
    "CLOCK",
    "CONTROLLER_STATUS",
    "DISTURBANCE_TRUTH",
    "DROP_RELEASE",
    "DROP_STATUS",
    "ENCODER",
    "ESTIMATOR_STATE",
    "IMU",
    "MAG",
    "PLANT_STATE",
    "RECORDER_PROGRESS",
    "RELEASE_TRUTH",
    "SENSOR_SYNC",
    "SENSOR_TRUTH",
    "STAR_TRACKER",
]

CLOCK = "/clock"  # rosgraph_msgs/Clock, published by the plant (sim time owner)
PLANT_STATE = "/plant/state"  # balloon_msgs/PlantState, truth, every plant step (100 Hz)
# balloon_msgs/SensorTruth: the truth the sensor emulators sample, a control period per message
SENSOR_TRUTH = "/plant/sensor_truth"
ACTUATOR_STATE = "/plant/actuator_state"  # balloon_msgs/ActuatorState, every control tick
DISTURBANCE_TRUTH = "/plant/disturbance"  # balloon_msgs/DisturbanceTruth, every control tick
RELEASE_TRUTH = "/plant/release_truth"  # balloon_msgs/ReleaseTruth, once, on release
STAR_TRACKER = "/sensors/star_tracker"  # balloon_msgs/StarTracker, 4 Hz, delayed
ENCODER = "/sensors/encoder"  # balloon_msgs/Encoder, control rate
IMU = "/sensors/imu"  # sensor_msgs/Imu, 100 Hz
MAG = "/sensors/mag"  # sensor_msgs/MagneticField, 100 Hz
SENSOR_SYNC = "/sensors/sync"  # balloon_msgs/SensorSync, lock-step barrier, control rate
ESTIMATOR_STATE = "/estimator/state"  # balloon_msgs/EstimatorState, control rate
ACTUATOR_COMMAND = "/actuator/command"  # balloon_msgs/ActuatorCommand, control rate
CONTROLLER_STATUS = "/controller/status"  # balloon_msgs/ControllerStatus, control rate
DROP_STATUS = "/drop/status"  # balloon_msgs/DropStatus, control rate
DROP_RELEASE = "/drop/release"  # balloon_msgs/ReleaseCommand, once
# balloon_msgs/Progress of the nodes outside the lock-step loop (every tick of sim time): the
# lock-stepped plant paces itself with them; not in ALL_TOPICS, not recorded
RECORDER_PROGRESS = "/recorder/progress"
ARBITER_PROGRESS = "/arbiter/progress"

ALL_TOPICS = {
    CLOCK: "rosgraph_msgs/msg/Clock",
    PLANT_STATE: "balloon_msgs/msg/PlantState",
    SENSOR_TRUTH: "balloon_msgs/msg/SensorTruth",
    ACTUATOR_STATE: "balloon_msgs/msg/ActuatorState",
    DISTURBANCE_TRUTH: "balloon_msgs/msg/DisturbanceTruth",
    RELEASE_TRUTH: "balloon_msgs/msg/ReleaseTruth",
    STAR_TRACKER: "balloon_msgs/msg/StarTracker",
    ENCODER: "balloon_msgs/msg/Encoder",
    IMU: "sensor_msgs/msg/Imu",
    MAG: "sensor_msgs/msg/MagneticField",
    SENSOR_SYNC: "balloon_msgs/msg/SensorSync",
    ESTIMATOR_STATE: "balloon_msgs/msg/EstimatorState",
    ACTUATOR_COMMAND: "balloon_msgs/msg/ActuatorCommand",
    CONTROLLER_STATUS: "balloon_msgs/msg/ControllerStatus",
    DROP_STATUS: "balloon_msgs/msg/DropStatus",
    DROP_RELEASE: "balloon_msgs/msg/ReleaseCommand",
}
