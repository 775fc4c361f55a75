"""File I/O with the outside world: rosbag2 bags (:mod:`.bags`, needs the ``deploy`` extra)."""
