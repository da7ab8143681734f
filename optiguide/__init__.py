"""OptiGuide: optically guided real-time control of a 7-axis amtec r7 arm, after
A. Krasnych, "Optisch geführtes Steuerungskonzept eines Roboters in Echtzeit" (2004)."""

import os

# The models' matrices are 3x3 to 8x8. OpenBLAS's worker threads would only spin after
# such calls and take the second core from the simulation (the closed loop measured ~6 %
# slower with them), from the HIL driver process and from the sweep workers: one thread,
# unless the user set it. It takes effect only if numpy is not loaded yet, so entry
# points and scripts import optiguide before numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
