site_name: fipy_seg
site_description: Size segregation of flowing polydisperse granular mixtures, on FiPy
docs_dir: docs
site_dir: build/site
strict: true
nav:
  - Home: index.md
  - Model and equations: model.md
  - Size and density: density.md
  - Numerics: numerics.md
  - Architecture: architecture.md
  - Verification: verification.md
  - Output and ParaView: output.md
  - Cases:
      - Chute (figures 3-6): cases/chute.md
      - Bounded heap: cases/heap.md
      - Conical heap: cases/cone.md
      - Size and density: cases/density.md
  - DEM validation: dem.md
  - Performance: performance.md
  - Sweeps: sweeps.md
  - Parallel runs (MPI): parallel.md
  - API reference: api.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 3
            members_order: source
