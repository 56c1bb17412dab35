"""measure: images -> star coordinates with covariance (OpenCV / scikit-image / NumPy)."""
