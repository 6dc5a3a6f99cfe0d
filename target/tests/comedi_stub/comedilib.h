/* A stand-in for comedilib.h with just the calls io_comedi.c uses, for test_comedi.c.
 * Device "/dev/comedi-stub": subdevice 0 analog input (range 0: -10..10 V, range 1:
 * 0..5 V; 16 bit), subdevice 1 analog output (range 0: -10..10 V, range 1: 0..5 V;
 * 12 bit), 4 channels each. Model: the reading on AI channel c, in volts, is
 * COMEDI_STUB_GAIN times the last voltage written to AO channel c. */
#ifndef COMEDI_STUB_H
#define COMEDI_STUB_H

typedef struct comedi_t_struct comedi_t;
typedef unsigned int lsampl_t;
typedef struct { double min, max; unsigned int unit; } comedi_range;
#define AREF_GROUND 0
#define UNIT_volt 0
#define COMEDI_STUB_GAIN 0.5

comedi_t *comedi_open(const char *filename);
int comedi_close(comedi_t *it);
comedi_range *comedi_get_range(comedi_t *it, unsigned int subdevice, unsigned int chan,
                               unsigned int range);
lsampl_t comedi_get_maxdata(comedi_t *it, unsigned int subdevice, unsigned int chan);
int comedi_data_read(comedi_t *it, unsigned int subd, unsigned int chan, unsigned int range,
                     unsigned int aref, lsampl_t *data);
int comedi_data_write(comedi_t *it, unsigned int subd, unsigned int chan, unsigned int range,
                      unsigned int aref, lsampl_t data);
int comedi_errno(void);
const char *comedi_strerror(int errnum);

/* test access: the last write and read */
struct comedi_stub_op { int valid; unsigned subd, chan, range, aref; lsampl_t data; };
extern struct comedi_stub_op comedi_stub_last_write, comedi_stub_last_read;
extern int comedi_stub_open_count;

#endif
