"""The RGB-D sensor's noise model, shared by the simulator that adds it and the pipeline that allows for it.

An Intel RealSense D435-class active stereo camera at 640 x 480: the axial (depth) error grows with
the square of the depth, sigma(z) = :data:`DEPTH_SIGMA_M_PER_M2` * z**2 (Intel's depth RMS error
model, about 2 mm at 1 m). ``sim.noise.DepthNoise`` draws it; ``pruning.depth`` tells outliers from it.
"""

#: [m / m^2] axial depth noise standard deviation per squared depth: sigma(z) = this * z^2.
DEPTH_SIGMA_M_PER_M2 = 0.002
