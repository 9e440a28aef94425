"""One thread per study worker, set before numpy, OpenCV or OpenBLAS start their thread pools.

The local pool already runs one worker per core; a worker whose BLAS also
started a thread per core would oversubscribe the machine. These variables
are read once, when the libraries load, so this module is the first one the
pool's forkserver imports (:data:`benchmarks.runner.WORKER_PRELOAD`); the
workers fork from it and inherit both the settings and the loaded modules.
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"
