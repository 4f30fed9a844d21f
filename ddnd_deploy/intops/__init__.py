"""Integer ops: the integer graph (``intgraph``), its arithmetic (``fixedpoint``), the numpy kernels
(``kernels``), one spec per op in a registry (``registry``, ``ops/``) and the oracle that runs the
graph through them. ``quant`` (calibration, QDQ, lowering), ``budget``, ``emit`` and ``verify``
read it; it imports none of them."""
