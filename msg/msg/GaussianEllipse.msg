# A 2-D Gaussian N(mean, covariance) fitted to (or predicted as) the projection of the target
# spacecraft in one camera image, together with its 1-sigma ellipse.
#
# Image coordinates are in pixels of the *source* image (the image named by header), with the
# origin at the centre of the top-left pixel, x pointing right and y pointing down.

# Header of the source image, copied unchanged (stamp and frame_id of the camera image).
std_msgs/Header header

# Mean (centre) of the Gaussian: [x, y], px.
float64[2] mean

# Covariance of the Gaussian, row-major 2x2: [xx, xy, yx, yy], px^2. Symmetric, positive definite.
float64[4] covariance

# Semi-major and semi-minor axis lengths of the 1-sigma contour of the Gaussian, px
# (square roots of the covariance eigenvalues; semi_major >= semi_minor).
float64 semi_major
float64 semi_minor

# Orientation of the major axis, rad, measured from +x towards +y (clockwise on screen),
# in (-pi/2, pi/2].
float64 angle

# Confidence in [0, 1]: 1 - JS(heatmap || fitted Gaussian) / ln 2, where JS is the
# Jensen-Shannon divergence in nats. 1 for ground truth.
float64 confidence

# True when the ellipse's axis-aligned bounding box leaves the image.
bool truncated

# Size of the source image, px.
uint32 image_width
uint32 image_height
