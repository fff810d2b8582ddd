# 640x480 camera with a typical wide-angle barrel lens, ROS camera_info format
# (as written by ROS camera_calibration / camera_info_manager). plumb_bob =
# OpenCV (k1, k2, p1, p2, k3). At the image corners (r = 0.8) the radial factor is 0.85,
# i.e. a corner pixel sits about 60 px inside where an ideal pinhole would put it.
image_width: 640
image_height: 480
camera_name: sim_640x480_distorted
camera_matrix:
  rows: 3
  cols: 3
  data: [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.28, 0.07, 0.0001, -0.0001, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [500.0, 0.0, 320.0, 0.0, 0.0, 500.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0]
