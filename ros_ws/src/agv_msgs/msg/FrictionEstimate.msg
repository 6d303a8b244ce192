# Online tyre/road friction estimate (agv_estimation), for the DIA.

std_msgs/Header header

# Estimated peak friction scale relative to the nominal tyre model [-] (1.0 = nominal).
float64 mu_scale

# Standard deviation of mu_scale [-].
float64 mu_scale_std

# True when the excitation was sufficient to update the estimate recently.
bool excited
