/* the config file, the command line and the key file */
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "check.h"
#include "config.h"

static char dir[] = "/tmp/msmcfgtestXXXXXX";

static const char *file(const char *name, const char *text, int mode)
{
    static char path[4][600];
    static int i;
    char *p = path[i++ % 4];
    snprintf(p, 600, "%s/%s", dir, name);
    FILE *f = fopen(p, "w");
    fputs(text, f);
    fclose(f);
    chmod(p, (mode_t)mode);
    return p;
}

static int parse(const char *text, char *err, size_t n, struct msm_config *c)
{
    msm_config_defaults(c);
    return msm_config_file(c, file("t.conf", text, 0644), err, n);
}

int main(void)
{
    struct msm_config c;
    char err[1024];
    CHECK(mkdtemp(dir) != NULL);
    msm_config_defaults(&c);
    CHECK(c.b.rated_lo == 0.0 && c.b.rated_hi == 5.0 && !strcmp(c.io, "sim"));

    CHECK(parse("# a comment\n\nio = comedi   # trailing\nbind = 127.0.0.1:9000\n"
                "rated_lo = -1.5\nrated_hi=2\nfs_min = 10\nfs_max = 20000\nmax_samples = 500\n"
                "max_set_bytes = 4096\nheartbeat_min = 0.1\nheartbeat_max = 3\n"
                "device = /dev/comedi3\nai_subdevice = 2\nai_channel = 5\nai_range = 1\n"
                "ao_subdevice = 3\nao_channel = 6\nao_range = 2\na_per_v = 0.5\n"
                "m_per_v = 1e-4\nm_offset = -2e-3\nlog_dir = /tmp/x y\nplant = p.bin\n"
                "key_file = k.hex\n", err, sizeof err, &c) == 0);
    CHECK(!strcmp(c.io, "comedi") && !strcmp(c.bind_host, "127.0.0.1") && c.port == 9000);
    CHECK(c.b.rated_lo == -1.5 && c.b.rated_hi == 2.0 && c.b.fs_min == 10 && c.b.fs_max == 20000);
    CHECK(c.b.max_samples == 500 && c.b.max_set_bytes == 4096);
    CHECK(c.b.heartbeat_min == 0.1 && c.b.heartbeat_max == 3);
    CHECK(!strcmp(c.comedi.device, "/dev/comedi3") && c.comedi.ai_subdev == 2 &&
          c.comedi.ai_chan == 5 && c.comedi.ai_range == 1 && c.comedi.ao_subdev == 3 &&
          c.comedi.ao_chan == 6 && c.comedi.ao_range == 2);
    CHECK(c.comedi.a_per_v == 0.5 && c.comedi.m_per_v == 1e-4 && c.comedi.m_offset == -2e-3);
    CHECK(!strcmp(c.log_dir, "/tmp/x y") && !strcmp(c.plant, "p.bin") && !strcmp(c.key_file, "k.hex"));

    /* errors: one line naming file, line and key; code 2 */
    CHECK(parse("io = sim\n\nfoo = 1\n", err, sizeof err, &c) == 2);
    CHECK(strstr(err, "t.conf:3: foo: unknown key") != NULL);
    CHECK(strchr(err, '\n') == NULL);
    CHECK(parse("rated_hi = lots\n", err, sizeof err, &c) == 2);
    CHECK(strstr(err, "t.conf:1: rated_hi: bad value") != NULL);
    CHECK(parse("fs_max = nan\n", err, sizeof err, &c) == 2 && strstr(err, ":1: fs_max:"));
    CHECK(parse("max_samples = -3\n", err, sizeof err, &c) == 2 && strstr(err, ":1: max_samples:"));
    CHECK(parse("max_samples = 12x\n", err, sizeof err, &c) == 2);
    CHECK(parse("io = serial\n", err, sizeof err, &c) == 2 && strstr(err, ":1: io:"));
    CHECK(parse("bind = nohost\n", err, sizeof err, &c) == 2 && strstr(err, ":1: bind:"));
    CHECK(parse("bind = h:70000\n", err, sizeof err, &c) == 2);
    CHECK(parse("just words\n", err, sizeof err, &c) == 2 && strstr(err, ":1:"));
    CHECK(parse("ai_channel = 99999999\n", err, sizeof err, &c) == 2);
    CHECK(parse("a_per_v = -1\n", err, sizeof err, &c) == 2 && strstr(err, ":1: a_per_v:"));
    CHECK(parse("\nrated_lo = 3\nrated_hi = 2\n", err, sizeof err, &c) == 2);
    CHECK(strstr(err, "t.conf:3: rated_hi: must be > rated_lo") != NULL);
    CHECK(parse("heartbeat_min = 2\nheartbeat_max = 1\n", err, sizeof err, &c) == 2 &&
          strstr(err, ":2: heartbeat_max:"));
    CHECK(msm_config_file(&c, "/nonexistent/x.conf", err, sizeof err) == 2);

    /* the command line overrides the file; --rated is not a flag */
    const char *cf = file("a.conf", "bind = 10.0.0.1:1\nlog_dir = /from/file\nrated_hi = 3\n", 0644);
    char *argv1[] = {"msmtarget", "--bind", "127.0.0.1:0", "--config", (char *)cf, "--no-rt",
                     "--runs", "2", "--port-file", "/tmp/pf", "--io", "sim", "--plant", "pl",
                     "--key-file", "kf", NULL};
    CHECK(msm_config_args(&c, 16, argv1, err, sizeof err) == 0);
    CHECK(!strcmp(c.bind_host, "127.0.0.1") && c.port == 0 && c.no_rt && c.runs == 2);
    CHECK(!strcmp(c.log_dir, "/from/file") && c.b.rated_hi == 3.0);
    CHECK(!strcmp(c.port_file, "/tmp/pf") && !strcmp(c.plant, "pl") && !strcmp(c.key_file, "kf"));
    char *argv2[] = {"msmtarget", "--rated", "0", "9", NULL};
    CHECK(msm_config_args(&c, 4, argv2, err, sizeof err) == 2 && strstr(err, "config file only"));
    char *argv3[] = {"msmtarget", "--bogus", NULL};
    CHECK(msm_config_args(&c, 2, argv3, err, sizeof err) == 2);
    char *argv4[] = {"msmtarget", "--runs", NULL};
    CHECK(msm_config_args(&c, 2, argv4, err, sizeof err) == 2);
    char *argv5[] = {"msmtarget", "--config", (char *)file("b.conf", "x = 1\n", 0644), NULL};
    CHECK(msm_config_args(&c, 3, argv5, err, sizeof err) == 2 && strstr(err, "b.conf:1: x:"));

    /* key files */
    uint8_t key[MSM_KEY_MAX];
    size_t len = 0;
    const char *k1 = file("k1", "00112233445566778899aabbccddeeff00112233445566778899AABBCCDDEEFF\n", 0600);
    CHECK(msm_key_load(k1, key, sizeof key, &len, err, sizeof err) == 0);
    CHECK(len == 32 && key[0] == 0x00 && key[1] == 0x11 && key[15] == 0xff && key[31] == 0xff);
    const char *k2 = file("k2", "00112233445566778899aabbccddeeff\n", 0644);
    CHECK(msm_key_load(k2, key, sizeof key, &len, err, sizeof err) == -1 && strstr(err, "chmod 600"));
    const char *k3 = file("k3", "0011223344556677\n", 0600);
    CHECK(msm_key_load(k3, key, sizeof key, &len, err, sizeof err) == -1 && strstr(err, "32 hex"));
    const char *k4 = file("k4", "zz112233445566778899aabbccddeeff\n", 0600);
    CHECK(msm_key_load(k4, key, sizeof key, &len, err, sizeof err) == -1);
    CHECK(msm_key_load("/nonexistent/k", key, sizeof key, &len, err, sizeof err) == -1);

    const char *names[] = {"t.conf", "a.conf", "b.conf", "k1", "k2", "k3", "k4"};
    for (size_t i = 0; i < sizeof names / sizeof *names; i++) {
        char p[600];
        snprintf(p, sizeof p, "%s/%s", dir, names[i]);
        unlink(p);
    }
    CHECK(rmdir(dir) == 0);
    return DONE();
}
