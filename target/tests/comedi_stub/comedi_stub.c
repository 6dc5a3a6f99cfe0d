/* The comedilib stand-in of comedilib.h here: an in-memory card. */
#include "comedilib.h"

#include <math.h>
#include <string.h>

struct comedi_t_struct { int open; double ao_volts[4]; };
static struct comedi_t_struct card;
static int err;
struct comedi_stub_op comedi_stub_last_write, comedi_stub_last_read;
int comedi_stub_open_count;

static comedi_range ranges[2] = {{-10.0, 10.0, UNIT_volt}, {0.0, 5.0, UNIT_volt}};

comedi_t *comedi_open(const char *filename)
{
    if (strcmp(filename, "/dev/comedi-stub") != 0) {
        err = 1;
        return NULL;
    }
    memset(&card, 0, sizeof card);
    card.open = 1;
    comedi_stub_open_count++;
    return &card;
}

int comedi_close(comedi_t *it)
{
    if (it != &card || !card.open)
        return -1;
    card.open = 0;
    comedi_stub_open_count--;
    return 0;
}

comedi_range *comedi_get_range(comedi_t *it, unsigned subdevice, unsigned chan, unsigned range)
{
    if (it != &card || subdevice > 1 || chan > 3 || range > 1)
        return NULL;
    return &ranges[range];
}

lsampl_t comedi_get_maxdata(comedi_t *it, unsigned subdevice, unsigned chan)
{
    if (it != &card || subdevice > 1 || chan > 3)
        return 0;
    return subdevice == 0 ? 65535u : 4095u;
}

int comedi_data_read(comedi_t *it, unsigned subd, unsigned chan, unsigned range, unsigned aref,
                     lsampl_t *data)
{
    if (it != &card || subd != 0 || chan > 3 || range > 1)
        return -1;
    comedi_stub_last_read = (struct comedi_stub_op){1, subd, chan, range, aref, 0};
    const comedi_range *r = &ranges[range];
    double v = COMEDI_STUB_GAIN * card.ao_volts[chan];
    double c = floor((v - r->min) / (r->max - r->min) * 65535.0 + 0.5);
    *data = c < 0 ? 0u : c > 65535.0 ? 65535u : (lsampl_t)c;
    comedi_stub_last_read.data = *data;
    return 1;
}

int comedi_data_write(comedi_t *it, unsigned subd, unsigned chan, unsigned range, unsigned aref,
                      lsampl_t data)
{
    if (it != &card || subd != 1 || chan > 3 || range > 1 || data > 4095u)
        return -1;
    comedi_stub_last_write = (struct comedi_stub_op){1, subd, chan, range, aref, data};
    const comedi_range *r = &ranges[range];
    card.ao_volts[chan] = r->min + (r->max - r->min) * (double)data / 4095.0;
    return 1;
}

int comedi_errno(void) { return err; }
const char *comedi_strerror(int errnum) { return errnum ? "no such stub device" : "ok"; }
