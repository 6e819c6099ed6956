"""Code generation: model artifact -> firmware model header (see :mod:`host.codegen.header`).

``softloop train deepc`` builds the artifact (:mod:`host.codegen.deepc_artifact`), ``softloop
codegen`` writes the header, ``python -m host.codegen.default`` (``make models``) the default one.
"""

from host.codegen.header import CodegenError, GENERATOR_VERSION, model_hash, render_header, write_header

__all__ = ["CodegenError", "GENERATOR_VERSION", "model_hash", "render_header", "write_header"]
