# A 3-D ellipsoid estimate of the target spacecraft, triangulated from the 2-D Gaussian
# ellipses of several views with known camera poses.

# frame_id: the frame of the estimate, which is the frame the camera poses are expressed in.
# stamp: the stamp of the newest view used.
std_msgs/Header header

# Centre of the ellipsoid (position, m) and orientation of its principal axes: the columns of
# the rotation matrix of this quaternion are the directions of semi_axes.x, .y and .z.
geometry_msgs/Pose pose

# Semi-axis lengths along the principal axes, m.
geometry_msgs/Vector3 semi_axes

# Number of views used for the estimate.
uint32 num_views

# Covariance of the centre position, row-major 3x3, m^2 (in the header frame).
float64[9] position_covariance

# RMS over the views of the per-view reprojection residual, px.
float64 residual

# Widest angle between the viewing directions used, rad. Small values mean a weak baseline.
float64 baseline_angle
