"""What the notebooks show: pictures, the paper's numbers, benchmarks, the notebook runner."""
