"""A MuJoCo quadruped on flat and rough terrain, registered with Gymnasium."""
