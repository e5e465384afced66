"""Camera-to-table calibration with a ChArUco board.

One concept per module: ``board`` (the spec, the OpenCV board, printable images),
``detection`` (board pose in one image), ``handeye`` (the mount from robot poses and board
poses), ``plane`` (the table plane in depth images), ``poses`` (where to look from),
``solve`` (captures -> calibration), ``file`` (the calibration file: write, load, check),
``report`` (residual table and overlay picture), ``target_color`` (the target's HSV ranges).

Imports only ``hardware`` (plain types), numpy and OpenCV; moving the robot belongs to the
app (``tso_app.cell.calibration_procedure``), which plans and gates every motion.
"""
