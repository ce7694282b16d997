"""Global localisation: pose stream protocol, client/servers, filterpy pose filter."""
