"""The sago web app: a thin viser front end over sago_core."""
