//! Case study II: the diesel engine air path (Wahlström & Eriksson 2011). Not yet implemented.
