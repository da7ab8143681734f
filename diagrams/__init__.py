"""The seed's scenario files (chapter 7), shipped as the package data
``optiguide.scenarios``: ``optiguide simulate --scenario experiment1`` finds them by name
(:func:`optiguide.resources.resolve_scenario`)."""
