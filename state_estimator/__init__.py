"""State estimation of the Go1 base from its IMU, joint encoders and foot forces."""
