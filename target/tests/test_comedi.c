/* io_comedi.c against the comedilib stand-in (tests/comedi_stub): channel, subdevice and
 * range selection, A -> V -> counts, counts -> V -> m, clamping, 0 A at the end, selftest */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "comedilib.h"
#include "io.h"
#include "selftest.h"

static struct msm_comedi_conf conf(void)
{
    struct msm_comedi_conf c;
    memset(&c, 0, sizeof c);
    snprintf(c.device, sizeof c.device, "/dev/comedi-stub");
    c.ai_subdev = 0; c.ai_chan = 2; c.ai_range = 0;  /* -10..10 V, 16 bit */
    c.ao_subdev = 1; c.ao_chan = 2; c.ao_range = 1;  /* 0..5 V, 12 bit */
    c.a_per_v = 0.5;   /* A/V */
    c.m_per_v = 1e-3;  /* m/V */
    c.m_offset = 1e-4; /* m */
    return c;
}

int main(void)
{
    struct msm_io io;
    char err[512];
    struct msm_comedi_conf c = conf();
    CHECK(msm_io_comedi_create(&io, &c, err, sizeof err) == 0);
    CHECK(!strcmp(io.name, "comedi") && comedi_stub_open_count == 1);
    /* created with 0 A out */
    CHECK(comedi_stub_last_write.valid && comedi_stub_last_write.data == 0);
    CHECK(io.open(&io, NULL) == MSM_OK);

    double h, y, x;
    /* 1 A -> 2 V (a_per_v 0.5) -> 2/5 * 4095 = 1638 counts, on subdevice 1 channel 2 range 1 */
    CHECK(io.write(&io, 1.0, &h) == 0 && isnan(h));
    CHECK(comedi_stub_last_write.subd == 1 && comedi_stub_last_write.chan == 2 &&
          comedi_stub_last_write.range == 1 && comedi_stub_last_write.aref == AREF_GROUND);
    CHECK(comedi_stub_last_write.data == 1638);
    /* the stub reads back 0.5 * 2.0002 V = 1.0001 V on AI channel 2; -> m */
    CHECK(io.read(&io, &y, &x) == 0 && isnan(x));
    CHECK(comedi_stub_last_read.subd == 0 && comedi_stub_last_read.chan == 2 &&
          comedi_stub_last_read.range == 0);
    double v_out = 1638.0 / 4095.0 * 5.0;
    double v_in = -10.0 + 20.0 * (double)comedi_stub_last_read.data / 65535.0;
    CHECK(fabs(v_in - 0.5 * v_out) <= 20.0 / 65535.0);
    CHECK(fabs(y - (1e-4 + 1e-3 * v_in)) < 1e-15);
    CHECK(fabs(y - 1.1e-3) < 1e-6);
    /* clamped to the output range, never wrapped */
    CHECK(io.write(&io, 100.0, &h) == 0 && comedi_stub_last_write.data == 4095);
    CHECK(io.write(&io, -1.0, &h) == 0 && comedi_stub_last_write.data == 0);
    CHECK(io.write(&io, NAN, &h) == 0 && comedi_stub_last_write.data == 0);
    CHECK(io.write(&io, 2.5, &h) == 0 && comedi_stub_last_write.data == 4095); /* 5 V exactly */
    CHECK(io.write(&io, 0.25, &h) == 0 && comedi_stub_last_write.data == 410); /* 0.5 V */
    io.close(&io);
    CHECK(comedi_stub_last_write.data == 0);

    /* selftest: a small current, readings with units, then 0 A */
    FILE *f = tmpfile();
    CHECK(msm_io_selftest(&io, 0.1, 0.02, 1000.0, f) == 0);
    CHECK(comedi_stub_last_write.data == 0);
    char line[512] = {0};
    rewind(f);
    CHECK(fgets(line, sizeof line, f) != NULL);
    CHECK(strstr(line, "0.1000 A") != NULL && strstr(line, " m ") != NULL);
    fclose(f);
    io.destroy(&io);
    CHECK(comedi_stub_open_count == 0);

    /* selection errors: no such device, channel, range; gains missing */
    c = conf();
    snprintf(c.device, sizeof c.device, "/dev/comedi9");
    CHECK(msm_io_comedi_create(&io, &c, err, sizeof err) == -1 && strstr(err, "/dev/comedi9"));
    c = conf();
    c.ai_chan = 7;
    CHECK(msm_io_comedi_create(&io, &c, err, sizeof err) == -1 && strstr(err, "channel 7"));
    CHECK(comedi_stub_open_count == 0);
    c = conf();
    c.ao_range = 4;
    CHECK(msm_io_comedi_create(&io, &c, err, sizeof err) == -1);
    c = conf();
    c.a_per_v = NAN;
    CHECK(msm_io_comedi_create(&io, &c, err, sizeof err) == -1 && strstr(err, "a_per_v"));
    /* another channel/range selection is honoured */
    c = conf();
    c.ao_chan = 0; c.ao_range = 0; c.ai_chan = 0; c.ai_range = 1; /* AO -10..10, AI 0..5 */
    CHECK(msm_io_comedi_create(&io, &c, err, sizeof err) == 0);
    CHECK(comedi_stub_last_write.chan == 0 && comedi_stub_last_write.data == 2048); /* 0 V */
    CHECK(io.write(&io, 2.0, &h) == 0 && comedi_stub_last_write.data == 2867); /* 4 V */
    CHECK(io.read(&io, &y, &x) == 0 && comedi_stub_last_read.chan == 0 &&
          comedi_stub_last_read.range == 1);
    v_in = 5.0 * (double)comedi_stub_last_read.data / 65535.0;
    CHECK(fabs(y - (1e-4 + 1e-3 * v_in)) < 1e-15 && fabs(v_in - 2.0) < 0.01);
    io.destroy(&io);
    CHECK(comedi_stub_last_write.data == 2048 && comedi_stub_open_count == 0);
    return DONE();
}
