"""The sensors' health: each IMU watched by its own monitor, the one flown on chosen among the healthy."""
