"""The dynamic-map core: numpy (and small numba kernels) only, no I/O, no click, no rosbags."""
