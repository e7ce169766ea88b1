# A 3-D ellipsoid estimate of the target spacecraft, triangulated from the 2-D Gaussian
# ellipses of several views with known camera poses.

# frame_id: the frame of the estimate, which is the frame the camera poses are expressed in.
# stamp: the stamp of the newest view in the window when the estimate was made (the views up
# to it were candidates); it increases from estimate to estimate, and starts over only when the
# estimator does (time going back, a reset).
std_msgs/Header header

# Centre of the ellipsoid (position, m) and orientation of its principal axes: the columns of
# the rotation matrix of this quaternion are the directions of semi_axes.x, .y and .z.
geometry_msgs/Pose pose

# Semi-axis lengths along the principal axes, m.
geometry_msgs/Vector3 semi_axes

# Number of views used for the estimate.
uint32 num_views

# Covariance of the centre position, row-major 3x3, m^2 (in the header frame).
# Element 0 is -1 when there is no estimate of it (the refinement is off), as in sensor_msgs/Imu.
float64[9] position_covariance

# Covariance of the orientation, row-major 3x3, rad^2: of a small rotation vector about the
# header frame's x, y, z axes, applied to pose.orientation from the left (the rotation block of
# geometry_msgs/PoseWithCovariance). Element 0 is -1 when there is no estimate of it (the
# refinement is off, or the views cannot determine the rotation, e.g. of a sphere).
float64[9] orientation_covariance

# RMS over the views of the per-view reprojection residual, px.
float64 residual

# Widest angle between the viewing directions used, rad. Small values mean a weak baseline.
float64 baseline_angle
