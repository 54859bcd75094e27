//! perception (in progress)
