# Online tyre/road friction estimate (agv_estimation), for the DIA, the trajectory's governor and
# the servos (docs/interfaces.md, "One friction value through the chain").

std_msgs/Header header

# Estimated peak friction scale per axle [1 (front), 2 (rear)], relative to the nominal tyre
# model [-] (1.0 = nominal). Wheels 1L, 1R have axle 1's, 2L, 2R axle 2's.
float64[2] axle_mu_scale

# Their standard deviations [-].
float64[2] axle_mu_scale_std

# The lower axle's scale: what the whole vehicle can count on [-].
float64 mu_scale

# Standard deviation of mu_scale [-].
float64 mu_scale_std

# True when the excitation was sufficient to update the estimate recently.
bool excited
