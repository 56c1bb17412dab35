"""adjust: least-squares attitude with covariance, and predicted-precision formulas."""
