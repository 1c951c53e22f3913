//! apf (to be written).
