"""wdn-control: learn pump ON/OFF pressure thresholds on an EPANET model."""

import warnings

__version__ = "0.1.0"

# WNTR's reader warns about what it reads in an INP (an unused curve, say) with its own
# source line, also for the temporary INPs written here: the operator's own INP is
# checked by the diagnosis instead, which says where and what to do.
warnings.filterwarnings("ignore", category=UserWarning, module=r"wntr(\.|$)")
