"""Seeing the capture: the 3-D scene (``scene``, pure; ``publishers``, its ROS side), self-describing
bags (``bagmodel``), the animation of a run (``animate``) and the Foxglove layout (``layout``)."""
