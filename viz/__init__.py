"""Views: meshcat scenes, paths and episodes, exported as self-contained HTML (``meshcat_view``,
``episode``, ``html``), configuration-space figures (``figure2d``), obstacle tracks (``tracks``) and
headless-browser rendering (``browser``). Installed as ``fastron_ompl.viz`` from the ``viz/`` folder."""
