"""The cell's models (the arm and the slide), shipped as the package data
``optiguide.models`` and found through :mod:`optiguide.resources`; written by
``scripts/generate_models.py`` from optiguide's kinematics and cell geometry."""
