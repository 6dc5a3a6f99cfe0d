"""The block diagram of the thesis's closed loop (Fig. 3.8): hysteresis models, linear
dynamics, the sensor, the PI, the inversion-free feedforward and the loop that composes
them. Each block is a numba step function over its own state arrays plus a small Python
class that owns parameters, allocates state and validates input."""
