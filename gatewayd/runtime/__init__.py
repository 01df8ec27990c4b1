"""The running daemon: the Gateway object graph, device tasks, control socket, systemd integration."""
