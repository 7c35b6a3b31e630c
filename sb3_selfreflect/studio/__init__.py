"""The car studio: the sonar car's world drawn and driven in a browser (``sb3-selfreflect car-studio``)."""
