//! PX4 SITL (SIH quadcopter): start on a free instance, fly from its
//! ground-station link.
