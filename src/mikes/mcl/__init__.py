"""Monte Carlo localization (Probabilistic Robotics ch. 8; the thesis's ch. 1.3 and 5.1.6).

Composable pieces, one file each (beluga's layout); :class:`~mikes.mcl.filter.Mcl` only
composes them.

Contracts (written once, here)
------------------------------
- **Particles** are a float64 array ``(N, 3)`` of ``[x_mm, y_mm, heading_rad]`` in the map
  frame (heading clockwise from map up), with weights ``(N,)`` float64 summing to 1.
- **Motion model** (:mod:`.motion`): ``sample(particles, delta, rng) -> particles`` moves every
  particle by an :class:`~mikes.odometry.OdometryDelta` (a motion in the robot's own frame) with
  noise drawn from ``rng``; with zero noise it is exact.
- **Sensor models** (:mod:`.sensor`, :mod:`.compass`): ``log_likelihood(particles, measurement)
  -> (N,)`` of log p(z | x), up to a constant shared by all particles. A scan is first turned
  into :class:`~mikes.mcl.sensor.Beams` (valid beams, rear sector dropped, thinned evenly, in
  the robot frame with the lidar's mounting offset applied), so any laser of any beam count and
  field of view works.
- **Resampling** (:mod:`.resample`): ``systematic(weights, n, rng) -> indices``; the policy
  ``ess(weights) < ratio·N`` decides when.
- **KLD sampling** (:mod:`.kld`): how many particles the next set needs, between the configured
  minimum and maximum.
- **Estimate** (:mod:`.estimate`): hypotheses = clusters of weight on a coarse x/y/heading grid,
  read from the weighted posterior (before resampling); the strongest gives the pose (weighted
  mean, circular mean heading), spread and position covariance, and ``localized`` is true only
  when it clearly dominates and its covariance's major axis (the along-corridor uncertainty) is
  small.
- **Jump gate** (:mod:`.gate`): the reported hypothesis moves to a far one only after it has
  stayed the strongest for a few updates (a look-alike that wins once is not reported).

Nothing here has threads, I/O or a clock; randomness only comes from an injected
``numpy.random.Generator``. Times are explicit (``Scan.t_s``).
"""

from mikes.mcl.estimate import Estimate, Hypothesis
from mikes.mcl.filter import Mcl
from mikes.mcl.gate import JumpGate

__all__ = ["Estimate", "Hypothesis", "JumpGate", "Mcl"]
