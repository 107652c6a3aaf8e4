"""Target perception: a detector's mask and the depth image -> ``TargetObs`` (Sec. III-A, V).

Three detectors end in one measurement (``target.target_from_mask``): ``color`` (the batched HSV
range test, pure JAX), ``tracker`` (the robot's OpenCV CamShift; the only module that imports
OpenCV) and ``segmentation`` (the simulator's ground-truth mask). ``moments`` (centroid, size,
major-axis angle) and ``depth`` (median depth, plane tilt) are the measurement's parts; ``noise`` is
the simulated detector's error model. This package imports none of its modules: import the one you use.
"""
