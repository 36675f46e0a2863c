"""Coupling layer, verification registry and command line of the hybrid FE + MCA framework.

Theory: docs/DESIGN.md (brief), docs/METHOD.md (the method: MCA, Wilkins scheme, coupling),
hybrid/MULTISTEP.md; outputs and ``HYBRID_VERBOSE=1`` (JIT build log): docs/OUTPUT.md.
"""
