"""One robot's mind: estimation, consensus, safe cell, planning and control (pure core), and the robot node."""
