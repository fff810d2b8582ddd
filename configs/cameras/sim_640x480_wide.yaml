%YAML:1.0
---
# Wide-angle ideal 640x480 pinhole camera (a wide board camera class, e.g. 90-100 deg
# diagonal): no lens distortion.
# OpenCV cv2.FileStorage format, keys as written by OpenCV's calibration sample.
# Horizontal field of view 2*atan(320/360) = 83.3 deg, vertical 2*atan(240/360) = 67.4 deg.
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 360., 0., 320., 0., 360., 240., 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
