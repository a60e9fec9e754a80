"""usvs: image-moments-based ultrasound visual servoing, simulated end to end.

Data flow (see ../shared/DESIGN.md): scene → section (or B-mode image → segment) → moments →
features → interaction → servo → robot (mink IK) → MuJoCo → record / report.
"""

__version__ = "0.1.0"
