"""Images to 3D: interest points, correlation matching, dense propagation, disparity, clouds."""
