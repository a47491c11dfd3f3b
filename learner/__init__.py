"""Learning: lifted models, the iteration-domain Kalman filter, the QP input update and ILC algorithms."""
