"""gatewayctl: the command-line tool that reads segments directly and asks the daemon for status."""
