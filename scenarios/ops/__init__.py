"""Operating a deployment: certificates and Zenoh configs (sff certs), and watching a live run
(sff watch)."""
