image: l_shape_yaw.pgm
resolution: 0.05
origin: [2.0, -1.5, 0.5235987755982988]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
