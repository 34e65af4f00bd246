image_width: 512
image_height: 424
camera_name: kinect2_ir_196605135147
camera_matrix:
  rows: 3
  cols: 3
  data: [366.94757270064110, 0, 242.98551682775121, 0, 364.79117165721783, 207.69853575457685, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.096558110377123016, -0.28298244017989416, 0.00015889951609432634, -0.00050751483524871712, 0.10523948765859192]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [366.94757270064110, 0, 242.98551682775121, 0, 0, 364.79117165721783, 207.69853575457685, 0, 0, 0, 1, 0]
