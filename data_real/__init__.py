"""Real photographs with a known camera, for checking ``course sfm`` beyond synthetic data.

- ``data_real.motorcycle``: the Middlebury 2014 "Motorcycle" stereo pair as shipped inside
  scikit-image (``skimage.data.stereo_motorcycle``, no download), written as a course
  dataset (``1.png``, ``2.png``, ``calibration.txt``), with its ground truth (the rectified
  pose and the disparity map) and the accuracy measures of a two-view reconstruction.
"""
