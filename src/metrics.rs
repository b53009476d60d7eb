//! Metrics of the paper (§4): grouped RMSE, rollout horizons, NLL, PICP, MPIW, calibration, paired t intervals.
