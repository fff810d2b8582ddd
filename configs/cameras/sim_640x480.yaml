%YAML:1.0
---
# Ideal 640x480 pinhole camera of the emulator (sim_bridge.render): no lens distortion.
# OpenCV cv2.FileStorage format, keys as written by OpenCV's calibration sample.
# Horizontal field of view 2*atan(320/500) = 65.2 deg, vertical 51.3 deg.
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
