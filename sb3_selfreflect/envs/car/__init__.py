"""SonarCar-v0 and SonarCarUTrap-v0: the article's car with three sonars, and its maps."""
