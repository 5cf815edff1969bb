"""The scenes shipped with fastron-ompl (package data): ``load_scene("panda_shelf")`` finds them by name."""
