"""fleet: decentralized formation tracking of unicycle fleets (Fang & Antsaklis), in-process or over Zenoh."""
