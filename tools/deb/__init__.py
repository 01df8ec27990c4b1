"""Building gatewayd's Debian package (make deb): the dependency table, the build and wheel scripts."""
