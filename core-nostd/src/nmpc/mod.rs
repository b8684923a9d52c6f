//! Nonlinear model-predictive control of a differential-drive robot (in progress).
