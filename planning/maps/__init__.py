"""Maps: loading a map or room file, the occupancy grid, room extraction, outline
simplification and the room picture (``room.png``)."""
