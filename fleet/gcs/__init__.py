"""The ground-station side: the fleet link that commands, streams to and listens to many vehicles."""
