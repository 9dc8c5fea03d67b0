# The HTTP service (issue: rendering service). Empty until it lands.
