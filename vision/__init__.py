"""Pure image kernels: forced-landing site selection, surface classification and
depth/terrain metrics. No I/O, no clocks, no asyncio."""
