"""The bottom package of the pmsm workspace: every shared definition, once.

* :mod:`pmsm_common.drive`: the drive profile (loop rate, speed per volt, converter ranges
  and resolution, nominal model, motor data, load gain), read from ``profiles/<name>.yaml``.
* :mod:`pmsm_common.params`: parameter specifications (name, default, range, description),
  validation and the defaults they write; rclpy-free.
* :mod:`pmsm_common.paths`: where files go outside a run folder (``<ROS home>/pmsm``).
* :mod:`pmsm_common.jit`: ``njit``, numba with a disk cache keyed on the hash of the kernels'
  sources (a kernel never runs stale code; clones, venvs and install trees share the compiled
  cache), compiled at first use, numba imported only then.
* :mod:`pmsm_common.deferred`: scipy's large subpackages imported at their first use, not at
  ``import`` (this package defers them when it is first imported: fast node starts).
* :mod:`pmsm_common.ros_runtime`: the ROS side: QoS profiles of the loop topics, the
  executor / spin / shutdown helper and the parameter declaration helper (rclpy).
* :mod:`pmsm_common.deadline`: deadline accounting of a periodic loop against its nominal
  schedule (on time, late, overrun, skipped periods); rclpy-free.
* :mod:`pmsm_common.quantile`: percentiles of a loop's timing window from one sort (what
  ``np.percentile`` gives, at a tenth of its cost); rclpy-free.
* :mod:`pmsm_common.dds`: the Fast DDS profile of every pmsm process (user traffic over UDP,
  not shared memory) and ``use_profile()``; rclpy-free.
"""

from pmsm_common.deferred import DEFERRED as _DEFERRED
from pmsm_common.deferred import defer as _defer

_defer(*_DEFERRED)
