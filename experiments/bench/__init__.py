"""The renderer measured: the speed suite against brute force and peers, and the host checks."""
