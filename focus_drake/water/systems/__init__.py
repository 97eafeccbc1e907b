"""The watering scene's Drake systems: the pour controller (goal pose -> the container's
desired state) and the desired-state override of the station."""
